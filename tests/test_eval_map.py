"""Map metrics on point sets built so that every score is known exactly."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

from chimera.cli import app
from chimera.errors import ChimeraError, DataError
from chimera.eval import evaluate_map, evaluate_map_files
from chimera.eval.map_metrics import labels_from_colors, semantic_scores
from chimera.io.gt_points import read_gt_points as load_gt_points
from chimera.io.ply import write_ply

STEP = 0.02  # the ground-truth surface grid spacing


def grid(nx: int = 51, ny: int = 51) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """A z=0 plane sampled every 2 cm; label 1 for x < 0.5, 2 beyond, row y=0 void."""
    ix, iy = np.meshgrid(np.arange(nx), np.arange(ny), indexing="ij")
    ix, iy = ix.ravel(), iy.ravel()
    points = np.column_stack([ix * STEP, iy * STEP, np.zeros(ix.size)])
    labels = np.where(ix < 25, 1, 2)
    labels[iy == 0] = 0
    return points, labels, ix


def test_offset_surface_and_outliers_give_exact_accuracy() -> None:
    points, labels, _ = grid()
    lifted = points + np.array([0.0, 0.0, 0.03])  # the nearest truth is straight below: 3 cm
    outliers = points[:100] + np.array([0.0, 0.0, 0.10])  # 10 cm above: beyond the 5 cm threshold
    m = evaluate_map(np.vstack([lifted, outliers]), None, points, labels, threshold=0.05)
    n_in, n_out = len(lifted), len(outliers)
    assert m.accuracy_rmse == pytest.approx(
        np.sqrt((n_in * 0.03**2 + n_out * 0.10**2) / (n_in + n_out)), rel=1e-12
    )
    assert m.accuracy_median == pytest.approx(0.03)
    assert m.precision == pytest.approx(n_in / (n_in + n_out), rel=1e-12)
    assert m.completeness == 1.0
    assert m.completeness_mean == pytest.approx(0.03)
    assert m.semantic_accuracy is None and m.miou is None


def test_half_mesh_completeness_counts_the_covered_columns() -> None:
    points, labels, ix = grid()
    half = points[ix < 25]  # columns 0..24 (x <= 0.48 m)
    m = evaluate_map(half, None, points, labels, threshold=0.05)
    # truth columns 25 (2 cm away) and 26 (4 cm) are covered, 27 (6 cm) is not
    assert m.completeness == pytest.approx(27 / 51, rel=1e-12)
    assert m.precision == 1.0 and m.accuracy_rmse == 0.0


def test_label_transfer_scores_known_confusion() -> None:
    points, labels, ix = grid()
    predicted = labels.copy()
    predicted[labels == 0] = 2  # void truth is never scored, whatever the prediction
    predicted[ix == 10] = 2  # one column of class 1 mislabelled (50 labelled points)
    m = evaluate_map(points, predicted, points, labels, threshold=0.05)
    assert m.semantic_points == 51 * 50
    assert m.semantic_accuracy == pytest.approx(2500 / 2550, rel=1e-12)
    assert m.class_iou[1] == pytest.approx(1200 / 1250, rel=1e-12)
    assert m.class_iou[2] == pytest.approx(1300 / 1350, rel=1e-12)
    assert m.miou == pytest.approx((1200 / 1250 + 1300 / 1350) / 2, rel=1e-12)


def test_semantic_scores_by_hand() -> None:
    s = semantic_scores(np.array([1, 1, 1, 2, 2, 3]), np.array([1, 1, 2, 2, 2, 0]))
    assert s["semantic_accuracy"] == pytest.approx(4 / 6)
    assert s["class_iou"] == pytest.approx({1: 2 / 3, 2: 2 / 3, 3: 0.0})
    assert s["miou"] == pytest.approx(4 / 9)
    only_predicted = semantic_scores(np.array([1, 1]), np.array([1, 4]))
    assert only_predicted["class_iou"] == pytest.approx({1: 0.5, 4: 0.0})


def test_colors_map_to_labels_and_unknown_colors_to_void() -> None:
    ids = np.array([0, 1, 7])
    table = np.array([[0, 0, 0], [200, 10, 10], [10, 200, 10]], dtype=np.uint8)
    colors = np.array([[10, 200, 10], [200, 10, 10], [1, 2, 3], [0, 0, 0]], dtype=np.uint8)
    labels, unmatched = labels_from_colors(colors, ids, table)
    assert labels.tolist() == [7, 1, 0, 0] and unmatched == 1


def test_bad_inputs_are_clear_errors(tmp_path: Path) -> None:
    points, labels, _ = grid(5, 5)
    with pytest.raises(ChimeraError, match="no vertices"):
        evaluate_map(np.zeros((0, 3)), None, points, labels)
    np.savez(tmp_path / "bad.npz", pts=points)
    write_ply(tmp_path / "m.ply", points)
    with pytest.raises(DataError, match=r"bad\.npz.*missing array"):
        evaluate_map_files(tmp_path / "m.ply", tmp_path / "bad.npz")


def _write_case(tmp_path: Path) -> tuple[Path, Path, Path, np.ndarray]:
    points, labels, ix = grid()
    predicted = labels.copy()
    predicted[ix == 10] = 2
    np.savez(tmp_path / "gt.npz", points=points.astype(np.float32), labels=labels.astype(np.uint8))
    (tmp_path / "labels.csv").write_text(
        "id,name,red,green,blue\n0,void,0,0,0\n1,wall,200,0,0\n2,floor,0,0,200\n"
    )
    lut = np.array([[0, 0, 0], [200, 0, 0], [0, 0, 200]], dtype=np.uint8)
    write_ply(tmp_path / "colored.ply", points, colors=lut[predicted])
    write_ply(tmp_path / "labelled.ply", points, vertex_properties={"label": predicted})
    return tmp_path / "gt.npz", tmp_path / "labels.csv", tmp_path / "colored.ply", predicted


def test_files_labels_from_property_or_colors_agree(tmp_path: Path) -> None:
    gt, labels_csv, colored, _ = _write_case(tmp_path)
    by_prop = evaluate_map_files(tmp_path / "labelled.ply", gt)
    by_color = evaluate_map_files(colored, gt, labels_csv)
    assert by_prop.miou == pytest.approx(by_color.miou, rel=1e-12)
    assert by_prop.semantic_accuracy == pytest.approx(2500 / 2550, rel=1e-6)
    assert by_color.summary()["class_iou"]["1:wall"] == pytest.approx(0.96, rel=1e-6)
    assert evaluate_map_files(colored, gt).miou is None  # colours alone carry no labels


def test_cli_eval_map_writes_json(tmp_path: Path) -> None:
    gt, labels_csv, colored, _ = _write_case(tmp_path)
    out = tmp_path / "out"
    res = CliRunner().invoke(
        app, ["eval", "map", str(colored), str(gt), "--labels", str(labels_csv), "-o", str(out)]
    )
    assert res.exit_code == 0, res.output
    data = json.loads((out / "map.json").read_text())
    assert data["completeness"] == 1.0 and data["accuracy_rmse"] == pytest.approx(0.0, abs=1e-6)
    assert data["miou"] == pytest.approx((1200 / 1250 + 1300 / 1350) / 2, rel=1e-6)
    assert set(data["class_iou"]) == {"1:wall", "2:floor"}


def test_synthetic_dataset_truth_scores_perfectly(tmp_path: Path) -> None:
    """The generator's labelled points and label colours, written as a mesh, score 100 %."""
    from chimera.datasets import generate
    from chimera.io.euroc import read_labels_csv

    root = generate(tmp_path / "ds", duration=0.5, seed=1, scale=0.05).path
    npz, labels_csv = root / "semantics/gt_labeled_points.npz", root / "semantics/labels.csv"
    points, labels = load_gt_points(npz)
    table = read_labels_csv(labels_csv)
    write_ply(tmp_path / "truth.ply", points, colors=table.color_lut()[labels])
    m = evaluate_map_files(tmp_path / "truth.ply", npz, labels_csv)
    assert m.accuracy_rmse == 0.0 and m.precision == 1.0 and m.completeness == 1.0
    assert m.unmatched_colors == 0
    assert m.semantic_accuracy == 1.0 and m.miou == 1.0
    assert m.semantic_points == int(np.sum(labels != 0)) > 0
    assert len(m.class_iou) >= 3
