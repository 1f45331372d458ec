"""Robust PGO end to end: clustered outliers, the four methods, and the CLI contracts."""

from __future__ import annotations

import json
import subprocess

import numpy as np
import pytest

import cli_helpers
from chimera.gnc import weighted_umeyama
from chimera.io.g2o import read_g2o, write_g2o
from chimera.pgo import robust_pgo
from chimera.pgo.robust import classify_edges, optimize_lm
from chimera.pgo.synthetic import make_outlier_graph


def run_cli(*args: str, cwd=None) -> subprocess.CompletedProcess[str]:
    return cli_helpers.run_cli(*args, cwd=cwd, timeout=300)


def ate(t: np.ndarray, gt: np.ndarray) -> float:
    _, R, c = weighted_umeyama(t, gt)
    return float(np.sqrt(np.mean(np.sum((t @ R.T + c - gt) ** 2, axis=1))))


@pytest.fixture(scope="module")
def clustered():
    return make_outlier_graph(num_poses=800, num_loops=80, outlier_fraction=0.5, seed=3)


def test_pcm_gnc_on_clustered_outliers(clustered):
    og = clustered
    res = robust_pgo(og.graph, "pcm+gnc")
    truth = og.is_inlier_loop
    precision = truth[res.accepted].mean()
    recall = truth[res.accepted].sum() / truth.sum()
    assert precision >= 0.99 and recall >= 0.9
    # the robust estimate is as good as the one from the true inliers only
    odometry, _ = classify_edges(og.graph)
    _, t_in = optimize_lm(
        og.graph, np.r_[odometry, np.flatnonzero(truth)], og.graph.rotations, og.graph.translations
    )
    assert ate(res.translations, og.gt_translations) <= 1.1 * ate(t_in, og.gt_translations)
    # without rejection the outliers wreck the trajectory
    plain = robust_pgo(og.graph, "none")
    assert ate(plain.translations, og.gt_translations) > 3 * ate(t_in, og.gt_translations)
    assert res.inlier_fraction == pytest.approx(len(res.accepted) / 80)


def test_methods_report_consistent_sets(clustered):
    og = clustered
    for method in ("pcm", "gnc"):
        res = robust_pgo(og.graph, method)
        assert len(res.accepted) + len(res.rejected) == 80
        assert np.intersect1d(res.accepted, res.rejected).size == 0
        assert og.is_inlier_loop[res.accepted].sum() >= 0.9 * og.is_inlier_loop.sum()
    with pytest.raises(Exception, match="unknown robust method"):
        robust_pgo(og.graph, "ransac")


def test_pgo_cli_contract(tmp_path, clustered):
    og = clustered
    src = tmp_path / "graph.g2o"
    write_g2o(src, og.graph)
    out, report = tmp_path / "opt.g2o", tmp_path / "report.json"
    r = run_cli(
        "pgo", str(src), "--robust", "pcm+gnc", "--certify", "--output", str(out),
        "--report", str(report),
    )  # fmt: skip
    assert r.returncode == 0, r.stderr
    rep = json.loads(report.read_text())
    accepted = {tuple(p) for p in rep["loop_closures"]}
    rejected = {tuple(p) for p in rep["rejected"]}
    g = og.graph
    true = {(int(g.edge_i[e]), int(g.edge_j[e])) for e in np.flatnonzero(og.is_inlier_loop)}
    assert len(accepted) + len(rejected) == 80 and not accepted & rejected
    assert len(accepted & true) / len(accepted) >= 0.99
    assert len(accepted & true) / len(true) >= 0.9
    assert rep["inlier_fraction"] == pytest.approx(len(accepted) / 80)
    for key in ("certified", "objective", "suboptimality_bound", "lambda_min", "duality_gap"):
        assert key in rep
    assert rep["certified"] is True
    opt = read_g2o(out)
    assert opt.num_poses == 800
    assert opt.num_edges == 799 + len(accepted)
    assert ate(opt.translations, og.gt_translations) < 0.5 * ate(g.translations, og.gt_translations)


def test_register_cli(tmp_path):
    from chimera.io.ply import write_ply

    rng = np.random.default_rng(0)
    src = rng.uniform(-0.5, 0.5, (300, 3))
    R = np.array([[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]])
    t = np.array([0.1, 0.2, 0.3])
    dst = src @ R.T + t
    dst[:200] = rng.uniform(-0.5, 0.5, (200, 3))  # 2/3 outliers
    write_ply(tmp_path / "src.ply", src)
    write_ply(tmp_path / "dst.ply", dst)
    r = run_cli("register", "src.ply", "dst.ply", "--noise-bound", "0.001", cwd=tmp_path)
    assert r.returncode == 0, r.stderr
    rep = json.loads((tmp_path / "registration.json").read_text())  # the documented default
    np.testing.assert_allclose(rep["rotation"], R, atol=1e-9)
    np.testing.assert_allclose(rep["translation"], t, atol=1e-9)
    assert rep["scale"] == 1.0
    assert rep["inliers"] == list(range(200, 300))
    # explicit correspondences (reversed order) and a bad file
    corr = tmp_path / "corr.csv"
    corr.write_text("src,dst\n" + "".join(f"{i},{i}\n" for i in range(299, -1, -1)))
    r = run_cli(
        "register", "src.ply", "dst.ply", "--correspondences", "corr.csv",
        "--noise-bound", "0.001", "--output", "r2.json", cwd=tmp_path,
    )  # fmt: skip
    assert r.returncode == 0, r.stderr
    assert len(json.loads((tmp_path / "r2.json").read_text())["inliers"]) == 100
    corr.write_text("0,1\n5,x\n")
    r = run_cli("register", "src.ply", "dst.ply", "--correspondences", "corr.csv", cwd=tmp_path)
    assert r.returncode == 1
    assert "corr.csv:2" in r.stderr
