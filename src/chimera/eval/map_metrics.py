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

A large ground truth (millions of points) is thinned first to one point per voxel of
``gt_resolution``: the points scored then follow the surface area at that resolution, not the
density the ground truth was written at, so the evaluation's cost is bounded by the scene's size.
Thinning applies to what is looked up from the truth (completeness and the semantic scores,
shares of surface that stay unbiased); accuracy looks from the mesh at every ground-truth point,
since the spacing of thinned points would add to each distance (README, "Evaluation cost", gives
the measured difference).
"""

from __future__ import annotations

from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np
from numba import njit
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
    gt_resolution: float = 0.0  # voxel size the ground truth was thinned at (0: every point)
    gt_points_scored: int = 0  # ground-truth points kept after thinning
    queried_points: int = 0  # nearest-neighbour queries made (the evaluation's work)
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
                "gt_resolution",
                "gt_points_scored",
                "queried_points",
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
        if self.gt_resolution > 0:
            rows.append(
                (
                    "GT points scored",
                    f"{self.gt_points_scored} (one per {100 * self.gt_resolution:g} cm voxel)",
                )
            )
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


@dataclass(frozen=True)
class GroundTruth:
    """Ground-truth points ready to score meshes against, prepared once (a run prepares them
    while its last outputs are written): every point's KD-tree for accuracy, the thinned points
    and their labels for completeness and the semantic scores."""

    points: int  # how many the ground truth has
    tree: cKDTree  # over every point
    scored: np.ndarray  # (M, 3) one per ``resolution`` voxel (every point at 0)
    scored_labels: np.ndarray | None  # (M,) int64
    resolution: float


def prepare_ground_truth(
    gt_points: np.ndarray, gt_labels: np.ndarray | None, gt_resolution: float = 0.0
) -> GroundTruth:
    """Thin GT points (N,3) (and labels (N,)) to one per ``gt_resolution`` voxel (0: every
    point) and index every point for the accuracy queries."""
    gt_points = np.asarray(gt_points, dtype=float).reshape(-1, 3)
    if len(gt_points) == 0:
        raise ChimeraError("the ground truth has no points: nothing to evaluate against")
    if not gt_resolution >= 0:
        raise ChimeraError(f"ground-truth resolution must be >= 0, got {gt_resolution}")
    n_gt = len(gt_points)
    labels = None if gt_labels is None else np.asarray(gt_labels).reshape(-1)
    if labels is not None and len(labels) != n_gt:
        raise ChimeraError(f"{len(labels)} ground-truth labels for {n_gt} points")
    # accuracy looks up every point (thinning would add the kept points' spacing to each
    # distance): an unbalanced tree builds in a third of the time, built in a second thread
    # while the ground truth is thinned (both release the GIL)
    with ThreadPoolExecutor(max_workers=1) as pool:
        tree = pool.submit(cKDTree, gt_points, balanced_tree=False, compact_nodes=False)
        scored, scored_labels = gt_points, labels
        if gt_resolution > 0:
            keep = voxel_subsample(gt_points, gt_resolution)
            scored = gt_points[keep]
            scored_labels = None if labels is None else labels[keep]
        return GroundTruth(n_gt, tree.result(), scored, scored_labels, float(gt_resolution))


def evaluate_map(
    vertices: np.ndarray,
    vertex_labels: np.ndarray | None,
    gt_points: np.ndarray,
    gt_labels: np.ndarray | None,
    threshold: float = 0.05,
    class_names: dict[int, str] | None = None,
    vertex_label_prob: np.ndarray | None = None,
    gt_resolution: float = 0.0,
) -> MapMetrics:
    """Score mesh ``vertices`` (V,3) (and their labels (V,), or None) against GT points (N,3),
    thinned to one per ``gt_resolution`` voxel first (0: every point)."""
    _check_mesh(vertices, threshold)
    truth = prepare_ground_truth(gt_points, gt_labels, gt_resolution)
    return score_map(vertices, vertex_labels, truth, threshold, class_names, vertex_label_prob)


def _check_mesh(vertices: np.ndarray, threshold: float) -> None:
    if not threshold > 0:
        raise ChimeraError(f"map threshold must be positive, got {threshold}")
    if len(np.asarray(vertices).reshape(-1, 3)) == 0:
        raise ChimeraError("the mesh has no vertices: nothing to evaluate")


def score_map(
    vertices: np.ndarray,
    vertex_labels: np.ndarray | None,
    truth: GroundTruth,
    threshold: float = 0.05,
    class_names: dict[int, str] | None = None,
    vertex_label_prob: np.ndarray | None = None,
) -> MapMetrics:
    """:func:`evaluate_map` against a prepared ground truth."""
    _check_mesh(vertices, threshold)
    vertices = np.asarray(vertices, dtype=float).reshape(-1, 3)
    d_mesh = truth.tree.query(vertices, workers=-1)[0]
    gt_points, gt_labels = truth.scored, truth.scored_labels
    d_gt, nearest_vertex = distances_to_mesh(vertices, gt_points, exact_within=2 * threshold)
    covered = d_gt <= threshold
    semantic: dict[str, Any] = {}
    if vertex_labels is not None and gt_labels is not None:
        vertex_labels = np.asarray(vertex_labels).reshape(-1)
        if len(vertex_labels) != len(vertices):
            raise ChimeraError(f"{len(vertex_labels)} vertex labels for {len(vertices)} vertices")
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
        gt_points=truth.points,
        accuracy_rmse=float(np.sqrt(np.mean(d_mesh**2))),
        accuracy_mean=float(np.mean(d_mesh)),
        accuracy_median=float(np.median(d_mesh)),
        precision=float(np.mean(d_mesh <= threshold)),
        completeness=float(np.mean(covered)),
        completeness_mean=float(np.mean(d_gt)),
        class_names=dict(class_names or {}),
        gt_resolution=truth.resolution,
        gt_points_scored=len(gt_points),
        queried_points=len(vertices) + len(gt_points),
        **semantic,
    )


#: cap on the voxels of the distance transform that measures far ground truth (~0.1 GB peak;
#: a 30 x 20 x 8 m warehouse gets 13 cm voxels: mean far distance within 0.2 % of 10 cm's,
#: in half the time)
FAR_GRID_MAX_VOXELS = 2_000_000


def distances_to_mesh(
    vertices: np.ndarray, points: np.ndarray, exact_within: float
) -> tuple[np.ndarray, np.ndarray]:
    """Distance of each point to its nearest mesh vertex, and that vertex (``len(vertices)``
    for points farther than ``exact_within``).

    Exact up to ``exact_within``, which covers every decision made (coverage, label transfer).
    Beyond it the distance only enters ``completeness_mean``, and an exact nearest-neighbour
    query there is what made the evaluation slow: a map covering a part of a large scene leaves
    most of its ground truth metres away, where a KD-tree search visits a large share of the
    tree (9.3 M-point warehouse, 6 % mapped: ~50 s). Those points read a Euclidean distance
    transform of the vertices' voxel grid instead (voxel ``exact_within`` or coarser, at most
    ``FAR_GRID_MAX_VOXELS``), exact to within one voxel diagonal (< 1 s)."""
    from scipy import ndimage

    d, nearest = cKDTree(vertices).query(points, distance_upper_bound=exact_within, workers=-1)
    far = ~np.isfinite(d)
    if not far.any():
        return d, nearest
    lo = np.minimum(points.min(axis=0), vertices.min(axis=0))
    extent = np.maximum(points.max(axis=0), vertices.max(axis=0)) - lo
    res = max(exact_within, float(np.cbrt(np.prod(extent + exact_within) / FAR_GRID_MAX_VOXELS)))
    shape = np.floor(extent / res).astype(np.int64) + 1
    empty = np.ones(tuple(shape), dtype=bool)
    empty[tuple(np.floor((vertices - lo) / res).astype(np.int64).T)] = False
    cells = np.floor((points[far] - lo) / res).astype(np.int64)
    edt = ndimage.distance_transform_edt(empty, sampling=res)
    # a voxel's distance is between centres; no far point is nearer than exact_within
    d[far] = np.maximum(edt[tuple(cells.T)], exact_within)
    return d, nearest


def voxel_subsample(points: np.ndarray, resolution: float) -> np.ndarray:
    """Indices (increasing) of one point per occupied voxel of size ``resolution``: the one
    nearest the voxel's centre (to 1/64 of the voxel's half-diagonal; the first in input order
    on a tie), so the kept points keep their exact positions and are not drawn to a corner.

    One sort of packed (voxel, distance, index) integers, each computed in one pass of a numba
    kernel: a 9.3 M-point ground truth needs no (N, 3) temporaries (they had taken 0.9 GB)."""
    points = np.ascontiguousarray(points, dtype=np.float64).reshape(-1, 3)
    n = len(points)
    if n == 0:
        return np.zeros(0, np.int64)
    lo, hi = _cell_bounds(points, float(resolution))
    dims = hi - lo + 1
    idx_bits = max(int(n - 1).bit_length(), 1)
    key_bits = max(int(np.prod(dims.astype(object)) - 1).bit_length(), 1)
    if key_bits + 6 + idx_bits <= 63:
        packed = np.sort(_packed_keys(points, float(resolution), lo, dims, idx_bits))
        return np.sort(_first_per_voxel(packed, idx_bits))
    # a scene too large to pack: rank the voxels, then sort by (voxel, distance)
    scaled = points / resolution
    cells = np.floor(scaled)
    off = np.minimum(np.sum((scaled - cells - 0.5) ** 2, axis=1) * (63 / 0.75), 63).astype(np.int64)
    _, keys = np.unique(cells.astype(np.int64), axis=0, return_inverse=True)
    order = np.lexsort((off, keys.reshape(-1)))
    k = keys.reshape(-1)[order]
    return np.sort(order[np.r_[True, k[1:] != k[:-1]]])


@njit(cache=True, nogil=True)
def _cell_bounds(points: np.ndarray, resolution: float) -> tuple[np.ndarray, np.ndarray]:
    """Smallest and largest voxel index along each axis."""
    lo = np.full(3, np.iinfo(np.int64).max, np.int64)
    hi = np.full(3, np.iinfo(np.int64).min, np.int64)
    for i in range(points.shape[0]):
        for a in range(3):
            c = np.int64(np.floor(points[i, a] / resolution))
            lo[a] = min(lo[a], c)
            hi[a] = max(hi[a], c)
    return lo, hi


@njit(cache=True, nogil=True)
def _packed_keys(
    points: np.ndarray, resolution: float, lo: np.ndarray, dims: np.ndarray, idx_bits: int
) -> np.ndarray:
    """Per point: (voxel key << 6 + idx_bits) | (distance to the voxel centre, 6 bits) << idx_bits
    | index. The distance is the squared one in [0, 0.75] voxels^2, scaled to 0..63."""
    out = np.empty(points.shape[0], np.int64)
    for i in range(points.shape[0]):
        key = np.int64(0)
        d2 = 0.0
        for a in range(3):
            s = points[i, a] / resolution
            c = np.floor(s)
            r = s - c - 0.5
            d2 += r * r
            key = key * dims[a] + (np.int64(c) - lo[a])
        off = np.int64(min(d2 * (63 / 0.75), 63.0))
        out[i] = (key << (6 + idx_bits)) | (off << idx_bits) | np.int64(i)
    return out


@njit(cache=True, nogil=True)
def _first_per_voxel(packed: np.ndarray, idx_bits: int) -> np.ndarray:
    """The index of the first (nearest the centre) entry of each voxel in sorted keys."""
    out = np.empty(packed.shape[0], np.int64)
    mask = (np.int64(1) << idx_bits) - 1
    shift = 6 + idx_bits
    m = 0
    prev = np.int64(-1)
    for j in range(packed.shape[0]):
        v = packed[j] >> shift
        if j == 0 or v != prev:
            out[m] = packed[j] & mask
            m += 1
            prev = v
    return out[:m]


def semantic_scores(truth: np.ndarray, predicted: np.ndarray) -> dict[str, Any]:
    """Accuracy and per-class IoU over non-void classes present in ``truth`` or ``predicted``."""
    truth = np.asarray(truth, dtype=np.int64)
    predicted = np.asarray(predicted, dtype=np.int64)
    if truth.size == 0:
        return {"semantic_points": 0}
    # one pass over the points: the confusion counts per (truth, prediction) pair
    classes, inverse = np.unique(np.concatenate([truth, predicted]), return_inverse=True)
    k = len(classes)
    ti, pi = inverse[: truth.size], inverse[truth.size :]
    confusion = np.bincount(ti * k + pi, minlength=k * k).reshape(k, k)
    hits = np.diag(confusion)
    union = confusion.sum(axis=0) + confusion.sum(axis=1) - hits
    iou = {int(c): float(hits[i] / union[i]) for i, c in enumerate(classes) if c != VOID}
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
