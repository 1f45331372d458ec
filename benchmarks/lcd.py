"""Loop-closure detection precision/recall against ground-truth view overlap.

For every keyframe (one per 0.2 s) of synthetic sequences that revisit places, the detector runs
on the rectified stereo pair. A detected loop is *correct* when the two views overlap (at least
30 % of the query's depth pixels reproject, depth-consistent, into the match view) and its
relative pose is within 0.3 m / 5 degrees of the truth. A query is a *loop opportunity* when some
keyframe outside the exclusion window overlaps it by at least 50 %. Recall = opportunities with
a correct loop / opportunities. Compares the shipped (offline-trained) vocabulary with one built
incrementally at run time from the sequence's own keyframes, in the same run.

    .venv/bin/python benchmarks/lcd.py [--duration 40] [--seeds 11 12] [--scenes room warehouse]
"""

from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path

import cv2
import numpy as np
from rich.console import Console
from rich.table import Table

from chimera.core.geometry import invert_pose, rotation_angle
from chimera.datasets import generate
from chimera.io.euroc import EurocDataset
from chimera.lcd import LoopClosureConfig, LoopClosureDetector, default_vocabulary
from chimera.vio.camera import StereoRig


def _cam_poses(ds: EurocDataset, stamps_ns: np.ndarray) -> np.ndarray:
    gt = ds.ground_truth
    idx = np.clip(np.searchsorted(gt.stamps_ns, stamps_ns), 0, len(gt.stamps_ns) - 1)
    return gt.trajectory().poses[idx] @ ds.cam0.T_BS


def _overlap(ds: EurocDataset, depth_q: np.ndarray, depth_m: np.ndarray, T_wq, T_wm) -> float:
    """Fraction of the query's depth pixels seen, depth-consistently, by the match camera."""
    h, w = depth_q.shape
    v, u = np.mgrid[4:h:8, 4:w:8]
    z = depth_q[v, u]
    ok = z > 0
    pix = np.column_stack([u[ok], v[ok]]).astype(np.float64).reshape(-1, 1, 2)
    if len(pix) == 0:
        return 0.0
    K, dist = ds.cam0.K, ds.cam0.distortion
    rays = cv2.undistortPoints(pix, K, dist).reshape(-1, 2)
    P = np.column_stack([rays * z[ok, None], z[ok]])
    T = invert_pose(T_wm) @ T_wq
    Pm = P @ T[:3, :3].T + T[:3, 3]
    front = Pm[:, 2] > 0.1
    if not front.any():
        return 0.0
    proj, _ = cv2.projectPoints(Pm[front].reshape(-1, 1, 3), np.zeros(3), np.zeros(3), K, dist)
    proj = proj.reshape(-1, 2)
    ui, vi = np.rint(proj[:, 0]).astype(int), np.rint(proj[:, 1]).astype(int)
    inside = (ui >= 0) & (ui < w) & (vi >= 0) & (vi < h)
    zm = depth_m[vi[inside], ui[inside]]
    consistent = np.abs(zm - Pm[front][inside, 2]) < 0.05 * zm + 0.05
    return float(consistent.sum() / len(P))


def evaluate(path: Path, vocabulary: str, skip_revisited: bool = True) -> dict[str, float]:
    ds = EurocDataset.open(path)
    rig = StereoRig.from_calibration(ds.cam0, ds.cam1)
    config = LoopClosureConfig(vocabulary=vocabulary, skip_revisited=skip_revisited)
    det = LoopClosureDetector(rig, default_vocabulary(), config)
    kf_idx = list(range(0, len(ds), 4))
    frames = [ds.frame(k) for k in kf_idx]
    poses = _cam_poses(ds, np.array([f.stamp_ns for f in frames]))
    depths = [f.depth for f in frames]
    loops = []
    tic = time.perf_counter()
    for kf, f in enumerate(frames):
        loop = det.add_keyframe(kf, f.t, rig.rectify_left(f.left), rig.rectify_right(f.right))
        if loop is not None:
            loops.append(loop)
    elapsed = time.perf_counter() - tic
    stamps = np.array([f.t for f in frames])
    opportunities = 0
    for q in range(len(frames)):
        old = np.flatnonzero(stamps < stamps[q] - config.exclude_recent_s)
        near = old[np.linalg.norm(poses[old, :3, 3] - poses[q, :3, 3], axis=1) < 2.0]
        if any(_overlap(ds, depths[q], depths[m], poses[q], poses[m]) >= 0.5 for m in near):
            opportunities += 1
    correct_queries = set()
    n_correct = 0
    correct_pairs = set()
    T_BC = ds.cam0.T_BS
    for lp in loops:
        q, m = lp.query_id, lp.match_id
        T_true = invert_pose(poses[m] @ invert_pose(T_BC)) @ (poses[q] @ invert_pose(T_BC))
        E = invert_pose(T_true) @ lp.T_match_query
        ok = (
            _overlap(ds, depths[q], depths[m], poses[q], poses[m]) >= 0.3
            and np.linalg.norm(E[:3, 3]) < 0.3
            and np.degrees(rotation_angle(E[:3, :3])) < 5.0
        )
        n_correct += ok
        if ok:
            correct_queries.add(q)
            correct_pairs.add((m, q))
    false_after_pcm = _false_loops_after_pcm(
        poses @ invert_pose(T_BC), stamps, loops, correct_pairs
    )
    return {
        "keyframes": len(frames),
        "stored": det.stats.places,
        "loops": len(loops),
        "correct": n_correct,
        "precision": n_correct / len(loops) if loops else float("nan"),
        "recall": len(correct_queries) / opportunities if opportunities else float("nan"),
        "opportunities": opportunities,
        "ms_per_kf": 1e3 * elapsed / len(frames),
        "false_after_pcm": false_after_pcm,
    }


def _false_loops_after_pcm(body_gt, stamps, loops, correct_pairs) -> int:
    """Feed the loops to the online PCM+GNC pose graph over drifting odometry (ground truth with
    a 0.2 %/keyframe yaw bias and noise, VIO-like) and count the wrong loops it accepts."""
    from chimera.core.geometry import make_pose, so3_exp
    from chimera.pgo.online import OnlinePoseGraph

    rng = np.random.default_rng(0)
    pg = OnlinePoseGraph()
    T = body_gt[0]
    for k in range(len(body_gt)):
        if k:
            noise = make_pose(
                so3_exp(np.array([0, 0, 2e-4]) + rng.normal(0, 2e-4, 3)), rng.normal(0, 2e-3, 3)
            )
            T = T @ invert_pose(body_gt[k - 1]) @ body_gt[k] @ noise
        pg.add_keyframe(k, float(stamps[k]), T)
    for lp in loops:
        pg.add_loop_closure(lp.match_id, lp.query_id, lp.T_match_query, lp.covariance)
    if loops:
        pg.optimize()
    return sum(1 for pair in pg.accepted if pair not in correct_pairs)


# the default (revisits not stored), the same storing every keyframe, the run-time vocabulary
VARIANTS = (("shipped", True), ("shipped", False), ("incremental", True))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--duration", type=float, default=40.0)
    parser.add_argument("--seeds", type=int, nargs="+", default=[11])
    parser.add_argument("--scenes", nargs="+", default=["room", "warehouse"])
    parser.add_argument(
        "--datasets",
        type=Path,
        nargs="*",
        default=[],
        help="EuRoC datasets with depth0 and ground truth instead of generating",
    )
    parser.add_argument(
        "--workdir",
        type=Path,
        default=None,
        help="keep generated datasets here (default: a temporary folder)",
    )
    args = parser.parse_args()
    console = Console(width=160)
    table = Table(title="Loop-closure detection vs ground-truth overlap")
    for col in (
        "sequence",
        "vocabulary",
        "KFs",
        "stored",
        "loops",
        "precision",
        "recall",
        "opport.",
        "false after PCM",
        "ms/KF",
    ):
        table.add_column(col, justify="right")
    with tempfile.TemporaryDirectory() as tmp:
        tmp = args.workdir or tmp
        paths = list(args.datasets)
        for scene in [] if paths else args.scenes:
            for seed in args.seeds:
                out = Path(tmp) / f"{scene}_{seed}"
                if not (out / "mav0").is_dir():
                    console.print(f"generating {scene} seed {seed} ({args.duration:.0f} s)...")
                    generate(out, scene=scene, duration=args.duration, seed=seed)
                paths.append(out)
        for path in paths:
            for vocabulary, skip in VARIANTS:
                r = evaluate(path, vocabulary, skip)
                table.add_row(
                    path.name,
                    vocabulary if skip else f"{vocabulary}, every KF stored",
                    str(r["keyframes"]),
                    str(r["stored"]),
                    str(r["loops"]),
                    f"{r['precision']:.3f}",
                    f"{r['recall']:.3f}",
                    str(r["opportunities"]),
                    str(r["false_after_pcm"]),
                    f"{r['ms_per_kf']:.1f}",
                )
    console.print(table)


if __name__ == "__main__":
    main()
