"""Geometric and semantic accuracy of a reconstructed mesh against labelled ground-truth points.

Geometry follows the usual accuracy / completeness split: *accuracy* looks from the mesh
(distance of every mesh vertex to the nearest ground-truth surface point: RMSE and the share
within the threshold), *completeness* looks from the truth (share of ground-truth points with a
mesh vertex within the threshold). Semantics are scored on the ground-truth points that the mesh
covers: each takes the label of its nearest mesh vertex (nearest-neighbour label transfer), so
the scores are weighted by surface area (the points lie on a regular ~2 cm grid) rather than by
how densely the mesher happened to place vertices, and missing surface is left to completeness.
Void (id 0) ground-truth points are not scored and void is never a class; a void prediction on a
labelled point counts as a miss for that point's class.
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np
from scipy.spatial import cKDTree

from chimera.errors import ChimeraError, DataError
from chimera.io.gt_points import read_gt_points

VOID = 0


@dataclass(frozen=True)
class MapMetrics:
    """Scores of one mesh. Fractions are in [0, 1]; distances in metres.

    Semantic fields are None when the mesh carries no labels (or no labelled point is covered).
    ``class_iou`` maps label id → IoU for every class present in the ground truth or prediction.
    ``unmatched_colors`` counts vertices whose colour is not in the label table (scored as void).
    """

    threshold: float
    vertices: int
    gt_points: int
    accuracy_rmse: float
    accuracy_mean: float
    accuracy_median: float
    precision: float
    completeness: float
    completeness_mean: float
    semantic_points: int = 0
    semantic_accuracy: float | None = None
    miou: float | None = None
    class_iou: dict[int, float] = field(default_factory=dict)
    class_names: dict[int, str] = field(default_factory=dict)
    unmatched_colors: int = 0
    label_ece: float | None = None  # expected calibration error of the vertices' label_prob

    def summary(self) -> dict[str, Any]:
        """JSON-ready: every field, class IoUs keyed by name when known (``"3:chair"``)."""
        out = {
            k: getattr(self, k)
            for k in (
                "threshold",
                "vertices",
                "gt_points",
                "accuracy_rmse",
                "accuracy_mean",
                "accuracy_median",
                "precision",
                "completeness",
                "completeness_mean",
                "semantic_points",
                "semantic_accuracy",
                "miou",
                "unmatched_colors",
                "label_ece",
            )
        }
        out["class_iou"] = {self._class_key(c): v for c, v in sorted(self.class_iou.items())}
        return out

    def table_rows(self) -> list[tuple[str, str]]:
        t = f"{100 * self.threshold:g} cm"
        rows = [
            ("accuracy RMSE (mesh → GT)", f"{self.accuracy_rmse:.4f} m"),
            ("accuracy mean / median", f"{self.accuracy_mean:.4f} / {self.accuracy_median:.4f} m"),
            (f"vertices within {t} of GT", f"{100 * self.precision:.2f} %"),
            (f"completeness: GT within {t}", f"{100 * self.completeness:.2f} %"),
            ("completeness mean distance", f"{self.completeness_mean:.4f} m"),
            ("mesh vertices / GT points", f"{self.vertices} / {self.gt_points}"),
        ]
        if self.unmatched_colors:
            rows.append(("vertices of unknown colour (void)", str(self.unmatched_colors)))
        if self.semantic_accuracy is not None and self.miou is not None:
            rows += [
                ("semantic accuracy", f"{100 * self.semantic_accuracy:.2f} %"),
                ("mIoU", f"{100 * self.miou:.2f} %"),
            ]
            rows += [
                (f"  IoU {self._class_key(c)}", f"{100 * v:.2f} %")
                for c, v in sorted(self.class_iou.items())
            ]
        return rows

    def _class_key(self, c: int) -> str:
        name = self.class_names.get(c)
        return f"{c}:{name}" if name else str(c)


def evaluate_map(
    vertices: np.ndarray,
    vertex_labels: np.ndarray | None,
    gt_points: np.ndarray,
    gt_labels: np.ndarray | None,
    threshold: float = 0.05,
    class_names: dict[int, str] | None = None,
    vertex_label_prob: np.ndarray | None = None,
) -> MapMetrics:
    """Score mesh ``vertices`` (V,3) (and their labels (V,), or None) against GT points (N,3)."""
    vertices = np.asarray(vertices, dtype=float).reshape(-1, 3)
    gt_points = np.asarray(gt_points, dtype=float).reshape(-1, 3)
    if not threshold > 0:
        raise ChimeraError(f"map threshold must be positive, got {threshold}")
    if len(vertices) == 0:
        raise ChimeraError("the mesh has no vertices: nothing to evaluate")
    if len(gt_points) == 0:
        raise ChimeraError("the ground truth has no points: nothing to evaluate against")
    d_mesh, _ = cKDTree(gt_points).query(vertices, workers=-1)
    d_gt, nearest_vertex = cKDTree(vertices).query(gt_points, workers=-1)
    covered = d_gt <= threshold
    semantic: dict[str, Any] = {}
    if vertex_labels is not None and gt_labels is not None:
        vertex_labels = np.asarray(vertex_labels).reshape(-1)
        if len(vertex_labels) != len(vertices):
            raise ChimeraError(f"{len(vertex_labels)} vertex labels for {len(vertices)} vertices")
        gt_labels = np.asarray(gt_labels).reshape(-1)
        if len(gt_labels) != len(gt_points):
            raise ChimeraError(f"{len(gt_labels)} ground-truth labels for {len(gt_points)} points")
        scored = covered & (gt_labels != VOID)
        semantic = semantic_scores(gt_labels[scored], vertex_labels[nearest_vertex[scored]])
        if vertex_label_prob is not None and scored.any():
            from chimera.eval.calibration import expected_calibration_error

            nv = nearest_vertex[scored]
            correct = vertex_labels[nv] == gt_labels[scored]
            prob = np.asarray(vertex_label_prob, dtype=float).reshape(-1)[nv]
            semantic["label_ece"] = expected_calibration_error(prob, correct)
    return MapMetrics(
        threshold=float(threshold),
        vertices=len(vertices),
        gt_points=len(gt_points),
        accuracy_rmse=float(np.sqrt(np.mean(d_mesh**2))),
        accuracy_mean=float(np.mean(d_mesh)),
        accuracy_median=float(np.median(d_mesh)),
        precision=float(np.mean(d_mesh <= threshold)),
        completeness=float(np.mean(covered)),
        completeness_mean=float(np.mean(d_gt)),
        class_names=dict(class_names or {}),
        **semantic,
    )


def semantic_scores(truth: np.ndarray, predicted: np.ndarray) -> dict[str, Any]:
    """Accuracy and per-class IoU over non-void classes present in ``truth`` or ``predicted``."""
    truth = np.asarray(truth, dtype=np.int64)
    predicted = np.asarray(predicted, dtype=np.int64)
    if truth.size == 0:
        return {"semantic_points": 0}
    classes = np.setdiff1d(np.union1d(truth, predicted), [VOID])
    iou: dict[int, float] = {}
    for c in classes:
        t, p = truth == c, predicted == c
        iou[int(c)] = float(np.sum(t & p) / np.sum(t | p))
    return {
        "semantic_points": int(truth.size),
        "semantic_accuracy": float(np.mean(truth == predicted)),
        "miou": float(np.mean(list(iou.values()))) if iou else 0.0,
        "class_iou": iou,
    }


def labels_from_colors(
    colors: np.ndarray, table_ids: np.ndarray, table_colors: np.ndarray
) -> tuple[np.ndarray, int]:
    """Vertex label ids from exact RGB matches in a label table; unmatched colours become void.

    Returns the labels and how many vertices had a colour that is not in the table.
    """
    colors = np.asarray(colors)[:, :3].astype(np.int64)
    keys = (colors[:, 0] << 16) | (colors[:, 1] << 8) | colors[:, 2]
    tc = np.asarray(table_colors, dtype=np.int64)
    table_keys = (tc[:, 0] << 16) | (tc[:, 1] << 8) | tc[:, 2]
    order = np.argsort(table_keys, kind="stable")
    sorted_keys = table_keys[order]
    pos = np.clip(np.searchsorted(sorted_keys, keys), 0, len(sorted_keys) - 1)
    hit = sorted_keys[pos] == keys
    labels = np.where(hit, np.asarray(table_ids)[order][pos], VOID)
    return labels.astype(np.int64), int(np.sum(~hit))


def evaluate_map_files(
    mesh_path: str | Path,
    gt_points_path: str | Path,
    labels_csv: str | Path | None = None,
    threshold: float = 0.05,
) -> MapMetrics:
    """:func:`evaluate_map` on files: a PLY mesh and a ``gt_labeled_points.npz``.

    Vertex labels come from a per-vertex ``label`` property, or else from the vertex colours
    looked up in ``labels_csv``; without either, only geometry is scored.
    """
    from chimera.io.euroc import read_labels_csv
    from chimera.io.ply import read_ply

    mesh = read_ply(mesh_path)
    points, gt_labels = read_gt_points(gt_points_path)
    table = read_labels_csv(labels_csv) if labels_csv is not None else None
    vertex_labels = mesh.vertex_properties.get("label")
    unmatched = 0
    if vertex_labels is None and table is not None:
        if mesh.colors is None:
            raise DataError("mesh has neither a per-vertex 'label' nor colours to score", mesh_path)
        vertex_labels, unmatched = labels_from_colors(mesh.colors, table.ids, table.colors)
    names = dict(zip(table.ids.tolist(), table.names, strict=True)) if table is not None else {}
    metrics = evaluate_map(
        mesh.vertices, vertex_labels, points, gt_labels, threshold, names,
        mesh.vertex_properties.get("label_prob"),
    )  # fmt: skip
    return replace(metrics, unmatched_colors=unmatched)
