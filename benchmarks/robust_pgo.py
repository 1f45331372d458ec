"""Robust PGO benchmark: loop-closure precision / recall, ATE and time for four methods.

Methods, side by side: no rejection, GTSAM GNC alone (odometry as known inliers), PCM alone and
PCM+GNC (chimera's default). Graphs:

1. generated 2000-pose 3D tours, 200 loop candidates of which 10/50/80 % are outliers, random or in
   mutually consistent clusters, several seeds;
2. the iSAM graphs with ground truth (sphere2500 3D, manhattanOlson3500 and city10000 2D): their
   odometry, 200 of their loop closures minus the outlier share, plus injected outliers;
3. Kimera-RPGO's small test graphs, with the outcomes its tests expect;
4. PCM alone on 1000 candidates (target: < 1 s).

ATE is the RMSE of positions after a rigid alignment to ground truth; "ATE/ref" divides it by the
ATE of the estimate from the true inliers only (target: <= 1.1). Times are wall-clock on a shared
machine: noisy.

    .venv/bin/python benchmarks/robust_pgo.py [--seeds 3] [--skip-real] [--quick]
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import numpy as np
from scipy.spatial.transform import Rotation

from chimera.core.pose_graph import PoseGraph
from chimera.gnc import weighted_umeyama
from chimera.io.g2o import read_g2o
from chimera.pgo import PcmConfig, robust_pgo
from chimera.pgo.robust import build_pcm, classify_edges, dead_reckoning, optimize_lm
from chimera.pgo.synthetic import make_outlier_graph, outlier_loops

DATA = Path(__file__).resolve().parents[2] / "shared" / "data" / "pose_graphs"
METHODS = ("none", "gnc", "pcm", "pcm+gnc")
LEVELS = (0.1, 0.5, 0.8)


def ate(t: np.ndarray, gt: np.ndarray) -> float:
    _, R, c = weighted_umeyama(t, gt)
    return float(np.sqrt(np.mean(np.sum((t @ R.T + c - gt) ** 2, axis=1))))


def evaluate(graph, is_inlier, gt_t, label: str, rows: list[dict]) -> None:
    """Run every method on ``graph`` and append one row per method."""
    odometry, _ = classify_edges(graph)
    R0, t0 = dead_reckoning(graph)
    _, t_ref = optimize_lm(graph, np.r_[odometry, np.flatnonzero(is_inlier)], R0, t0)
    ref = ate(t_ref, gt_t)
    for method in METHODS:
        tic = time.perf_counter()
        res = robust_pgo(graph, method, initial=(R0, t0))
        elapsed = time.perf_counter() - tic
        tp = int(is_inlier[res.accepted].sum())
        rows.append(
            {
                "graph": label,
                "method": method,
                "precision": tp / max(len(res.accepted), 1),
                "recall": tp / max(int(is_inlier.sum()), 1),
                "ate": ate(res.translations, gt_t),
                "ate_ratio": ate(res.translations, gt_t) / ref,
                "time": elapsed,
            }
        )
        r = rows[-1]
        print(
            f"  {label:<28} {method:<8} P {r['precision']:.3f}  R {r['recall']:.3f}  "
            f"ATE {r['ate']:.3f} ({r['ate_ratio']:.2f}x)  {elapsed:.2f} s",
            flush=True,
        )


# --- iSAM format (measurements with upper-triangular sqrt-information, row-first) ----------


def read_isam(path: Path) -> tuple[int, list[tuple[int, int, np.ndarray, np.ndarray, np.ndarray]]]:
    """(dim, edges (i, j, R, t, information in g2o order)) from an iSAM EDGE2/ODOMETRY/EDGE3 file.
    3D angles are roll-pitch-yaw (R = Rz(yaw) Ry(pitch) Rx(roll))."""
    edges = []
    dim = 0
    for line in path.read_text().split("\n"):
        tok = line.split()
        if not tok:
            continue
        i, j = int(tok[1]), int(tok[2])
        v = np.array(tok[3:], dtype=float)
        if tok[0] in ("EDGE2", "ODOMETRY"):
            dim, k = 2, 3
            th = v[2]
            R = np.array([[np.cos(th), -np.sin(th)], [np.sin(th), np.cos(th)]])
            t = v[:2]
        elif tok[0] == "EDGE3":
            dim, k = 3, 6
            R = Rotation.from_euler("ZYX", v[5:2:-1]).as_matrix()
            t = v[:3]
        else:
            continue
        S = np.zeros((k, k))
        S[np.triu_indices(k)] = v[k:]
        edges.append((i, j, R, t, S.T @ S))
    return dim, edges


def chain(dim: int, edges: list) -> tuple[np.ndarray, np.ndarray]:
    """Poses by composing the consecutive edges (the ground truth files are noise-free)."""
    odo = sorted((e for e in edges if e[1] == e[0] + 1), key=lambda e: e[0])
    n = len(odo) + 1
    R = np.broadcast_to(np.eye(dim), (n, dim, dim)).copy()
    t = np.zeros((n, dim))
    for i, _, Re, te, _ in odo:
        R[i + 1] = R[i] @ Re
        t[i + 1] = t[i] + R[i] @ te
    return R, t


def isam_with_outliers(name: str, fraction: float, seed: int, num_loops: int = 200):
    dim, edges = read_isam(DATA / "isam_with_groundtruth" / f"{name}.txt")
    _, gt_edges = read_isam(
        DATA / "isam_with_groundtruth" / "groundtruth" / f"{name}_groundtruth.txt"
    )
    gt_R, gt_t = chain(dim, gt_edges)
    rng = np.random.default_rng(seed)
    odo = sorted((e for e in edges if e[1] == e[0] + 1), key=lambda e: e[0])
    loops = [e for e in edges if abs(e[1] - e[0]) > 1]
    n_out = round(fraction * num_loops)
    chosen = [loops[k] for k in rng.choice(len(loops), num_loops - n_out, replace=False)]
    pairs, Rs, ts = outlier_loops(gt_R, gt_t, n_out, rng, clustered=True)
    info_loop = chosen[0][4]
    allloops = chosen + [
        (int(p[0]), int(p[1]), R, t, info_loop) for p, R, t in zip(pairs, Rs, ts, strict=True)
    ]
    is_out = np.r_[np.zeros(len(chosen), bool), np.ones(n_out, bool)]
    order = rng.permutation(len(allloops))
    allloops = [allloops[k] for k in order]
    all_edges = odo + allloops
    n = len(gt_t)
    graph = PoseGraph(
        dim=dim,
        vertex_ids=np.arange(n, dtype=np.int64),
        rotations=np.broadcast_to(np.eye(dim), (n, dim, dim)).copy(),
        translations=np.zeros((n, dim)),
        edge_i=np.array([e[0] for e in all_edges], dtype=np.int64),
        edge_j=np.array([e[1] for e in all_edges], dtype=np.int64),
        edge_R=np.array([e[2] for e in all_edges]),
        edge_t=np.array([e[3] for e in all_edges]),
        information=np.array([e[4] for e in all_edges]),
        estimate_from_file=False,
    )
    graph.rotations, graph.translations = dead_reckoning(graph)
    is_inlier = np.r_[np.zeros(len(odo), bool), ~is_out[order]]
    return graph, is_inlier, gt_t


def summary(rows: list[dict]) -> None:
    print("\nworst case per method (over every graph above)")
    print(f"  {'method':<8} {'min P':>6} {'min R':>6} {'max ATE/ref':>12} {'median time':>12}")
    for m in METHODS:
        sel = [r for r in rows if r["method"] == m]
        if sel:
            print(
                f"  {m:<8} {min(r['precision'] for r in sel):6.3f} "
                f"{min(r['recall'] for r in sel):6.3f} {max(r['ate_ratio'] for r in sel):12.2f} "
                f"{np.median([r['time'] for r in sel]):11.2f}s"
            )


def kimera_graphs() -> None:
    folder = DATA / "kimera_rpgo"
    if not folder.exists():
        print("\n(kimera_rpgo graphs not available)")
        return
    print("\nKimera-RPGO test graphs (loops accepted / candidates)")
    for name in ("robot_a", "robot_b", "ordered", "unordered"):
        g = read_g2o(folder / f"{name}.g2o")
        _, cand = classify_edges(g)
        cells = []
        for label, cfg in (
            ("PCM(0,10)", PcmConfig(odom_threshold=0.0, loop_threshold=10.0)),
            ("PCM(100,100)", PcmConfig(odom_threshold=100.0, loop_threshold=100.0)),
        ):
            pcm, _ = build_pcm(g, cfg)
            cells.append(f"{label} {len(pcm.solve().accepted)}")
        for m in METHODS[1:]:
            cells.append(f"{m} {len(robust_pgo(g, m).accepted)}")
        print(f"  {name:<10} {len(cand):>3} candidates: " + "  ".join(cells))
    print("  expected (Kimera-RPGO tests): robot_a PCM(0,10) 0, PCM(100,100) 3")


def pcm_timing() -> None:
    og = make_outlier_graph(num_poses=4000, num_loops=1000, outlier_fraction=0.5, seed=0)
    build_pcm(og.graph)  # warm-up (imports, caches)
    tic = time.perf_counter()
    pcm, cand = build_pcm(og.graph)
    t_build = time.perf_counter() - tic
    tic = time.perf_counter()
    sol = pcm.solve()
    t_clique = time.perf_counter() - tic
    truth = og.is_inlier_loop[cand]
    print(
        f"\nPCM on 1000 candidates (4000 poses): consistency {t_build:.3f} s + max clique "
        f"{t_clique:.3f} s = {t_build + t_clique:.3f} s (target < 1 s); clique "
        f"{'proven maximum' if sol.optimal else 'NOT proven'}, precision "
        f"{truth[sol.accepted].mean():.3f}, recall {truth[sol.accepted].sum() / truth.sum():.3f}"
    )


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--seeds", type=int, default=3)
    ap.add_argument("--skip-real", action="store_true", help="skip the iSAM graphs")
    ap.add_argument("--skip-synthetic", action="store_true", help="skip the generated graphs")
    ap.add_argument(
        "--real-candidates", type=int, default=200, help="loop candidates per iSAM graph"
    )
    ap.add_argument("--quick", action="store_true", help="clustered outliers only, one seed")
    args = ap.parse_args()
    seeds = 1 if args.quick else args.seeds
    rows: list[dict] = []
    if not args.skip_synthetic:
        print("generated 2000-pose 3D graphs, 200 loop candidates")
        for clustered in (True,) if args.quick else (True, False):
            for frac in LEVELS:
                for seed in range(seeds):
                    og = make_outlier_graph(2000, 200, frac, clustered, seed=100 + seed)
                    kind = "clustered" if clustered else "random"
                    label = f"{kind} {int(frac * 100)}% s{seed}"
                    evaluate(og.graph, og.is_inlier_loop, og.gt_translations, label, rows)
        summary(rows)
    if not args.skip_real and (DATA / "isam_with_groundtruth").exists():
        real: list[dict] = []
        print(
            f"\niSAM graphs with ground truth, {args.real_candidates} candidates incl. injected "
            "clustered outliers"
        )
        names = (
            ("sphere2500", "manhattanOlson3500")
            if args.quick
            else ("sphere2500", "manhattanOlson3500", "city10000")
        )
        for name in names:
            for frac in LEVELS:
                graph, is_in, gt_t = isam_with_outliers(name, frac, 1, args.real_candidates)
                evaluate(graph, is_in, gt_t, f"{name} {int(frac * 100)}%", real)
        summary(real)
    kimera_graphs()
    pcm_timing()


if __name__ == "__main__":
    main()
