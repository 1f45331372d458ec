"""Loop-closure detection precision/recall against ground-truth view overlap.

Synthetic sequences (default: rooms and warehouses of seed 611, never used for tuning): for
every keyframe (one per 0.2 s) the detector runs on the rectified stereo pair. A detected loop is
*correct* when the two views overlap (at least 30 % of the query's depth pixels reproject,
depth-consistent, into the match view) and its relative pose is within 0.3 m / 5 degrees of the
truth. A query is a *loop opportunity* when some keyframe outside the exclusion window overlaps
it by at least 50 %. Recall = opportunities with a correct loop / opportunities (numerator and
denominator over the same queries); precision = correct loops / all loops. Compares the shipped
(offline-trained) vocabulary with one built incrementally at run time, in the same run.

``--rgbd DIR`` scores a real RGB-D sequence with poses (7-Scenes layout, e.g.
``../shared/data/rgbd_tsdf/7scenes_tsdf_fusion_python_every5th``) the same way: the detector
verifies with depth-backed 3D points (:mod:`chimera.lcd.rgbd`), and the place-recognition stage
alone is scored too (is the best-scoring older keyframe a revisit?).

    .venv/bin/python benchmarks/lcd.py [--sequences room:611 warehouse:611] [--duration 40]
    .venv/bin/python benchmarks/lcd.py \\
        --rgbd ../shared/data/rgbd_tsdf/7scenes_tsdf_fusion_python_every5th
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

from chimera.core.geometry import invert_pose
from chimera.datasets import generate
from chimera.io.euroc import EurocDataset
from chimera.lcd import LoopClosureConfig, LoopClosureDetector, Vocabulary, bow_score
from chimera.lcd.evaluation import loop_scores, pose_error, view_overlap
from chimera.lcd.rgbd import RgbdFolder, RgbdLoopDetector
from chimera.lcd.vocabulary import DEFAULT_VOCABULARY, orb_descriptors
from chimera.vio.camera import StereoRig

CORRECT_OVERLAP = 0.3
OPPORTUNITY_OVERLAP = 0.5
MAX_ERROR = (0.3, 5.0)  # metres, degrees


def _cam_poses(ds: EurocDataset, stamps_ns: np.ndarray) -> np.ndarray:
    gt = ds.ground_truth
    assert gt is not None, f"{ds.root}: no ground truth"
    idx = np.clip(np.searchsorted(gt.stamps_ns, stamps_ns), 0, len(gt.stamps_ns) - 1)
    return gt.trajectory().poses[idx] @ ds.cam0.T_BS


def _undistorted_depth(ds: EurocDataset, depth: np.ndarray) -> np.ndarray:
    """depth0 resampled onto the undistorted pinhole image (view_overlap is pinhole)."""
    h, w = depth.shape
    K, dist = ds.cam0.K, ds.cam0.distortion
    mx, my = cv2.initUndistortRectifyMap(K, np.asarray(dist), None, K, (w, h), cv2.CV_32FC1)
    return cv2.remap(depth.astype(np.float32), mx, my, cv2.INTER_NEAREST).astype(np.float64)


def _required(depth: np.ndarray | None, ds: EurocDataset) -> np.ndarray:
    assert depth is not None, f"{ds.root}: no depth0 (scoring needs ground-truth depth)"
    return depth


def _opportunities(stamps, poses, overlap, exclude_s: float) -> set[int]:
    """Queries some keyframe outside the exclusion window overlaps by >= OPPORTUNITY_OVERLAP."""
    out = set()
    for q in range(len(stamps)):
        old = np.flatnonzero(stamps < stamps[q] - exclude_s)
        near = old[np.linalg.norm(poses[old, :3, 3] - poses[q, :3, 3], axis=1) < 2.0]
        if any(overlap(q, m) >= OPPORTUNITY_OVERLAP for m in near):
            out.add(q)
    return out


def _is_correct(overlap: float, T_true: np.ndarray, T_est: np.ndarray) -> bool:
    dt, dr = pose_error(T_true, T_est)
    return overlap >= CORRECT_OVERLAP and dt < MAX_ERROR[0] and dr < MAX_ERROR[1]


def evaluate(
    path: Path, vocabulary: str, skip_revisited: bool = True, voc_file: Path = DEFAULT_VOCABULARY
) -> dict[str, float]:
    ds = EurocDataset.open(path)
    rig = StereoRig.from_calibration(ds.cam0, ds.cam1)
    config = LoopClosureConfig(vocabulary=vocabulary, skip_revisited=skip_revisited)
    det = LoopClosureDetector(rig, Vocabulary.load(voc_file), config)
    kf_idx = list(range(0, len(ds), 4))
    frames = [ds.frame(k) for k in kf_idx]
    poses = _cam_poses(ds, np.array([f.stamp_ns for f in frames]))
    depths = [_undistorted_depth(ds, _required(f.depth, ds)) for f in frames]
    loops = []
    tic = time.perf_counter()
    for kf, f in enumerate(frames):
        loop = det.add_keyframe(kf, f.t, rig.rectify_left(f.left), rig.rectify_right(f.right))
        if loop is not None:
            loops.append(loop)
    elapsed = time.perf_counter() - tic
    stamps = np.array([f.t for f in frames])

    def overlap(q: int, m: int) -> float:
        return view_overlap(depths[q], depths[m], ds.cam0.K, poses[q], poses[m])

    opportunities = _opportunities(stamps, poses, overlap, config.exclude_recent_s)
    T_BC = ds.cam0.T_BS
    body = poses @ invert_pose(T_BC)
    detections, correct_pairs = [], set()
    for lp in loops:
        q, m = lp.query_id, lp.match_id
        ok = _is_correct(overlap(q, m), invert_pose(body[m]) @ body[q], lp.T_match_query)
        detections.append((q, ok))
        if ok:
            correct_pairs.add((m, q))
    return _row(
        loop_scores(detections, opportunities), len(frames), det, loops, elapsed,
        false_after_pcm=_false_loops_after_pcm(body, stamps, loops, correct_pairs),
    )  # fmt: skip


def evaluate_rgbd(
    path: Path, vocabulary: str, voc_file: Path = DEFAULT_VOCABULARY
) -> dict[str, float]:
    """The detector on a real RGB-D sequence (depth-backed verification), every frame a
    keyframe; and the BoW stage alone: top-1 among keyframes outside the exclusion window."""
    folder = RgbdFolder.open(path)
    config = LoopClosureConfig(vocabulary=vocabulary)
    voc = Vocabulary.load(voc_file)
    grays = [folder.gray(i) for i in range(len(folder.frames))]
    depths = [folder.depth_m(i) for i in range(len(folder.frames))]
    h, w = grays[0].shape
    det = RgbdLoopDetector(folder.K, w, h, voc, config)
    loops = []
    tic = time.perf_counter()
    for i, (g, d) in enumerate(zip(grays, depths, strict=True)):
        loop = det.add_rgbd_keyframe(i, folder.frames[i].stamp, g, d)
        if loop is not None:
            loops.append(loop)
    elapsed = time.perf_counter() - tic
    stamps = np.array([f.stamp for f in folder.frames])
    poses = np.array([f.T_world_cam for f in folder.frames])
    cache: dict[tuple[int, int], float] = {}

    def overlap(q: int, m: int) -> float:
        if (q, m) not in cache:
            cache[q, m] = view_overlap(depths[q], depths[m], folder.K, poses[q], poses[m])
        return cache[q, m]

    opportunities = _opportunities(stamps, poses, overlap, config.exclude_recent_s)
    detections = [
        (
            lp.query_id,
            _is_correct(
                overlap(lp.query_id, lp.match_id),
                invert_pose(poses[lp.match_id]) @ poses[lp.query_id],
                lp.T_match_query,
            ),
        )
        for lp in loops
    ]
    scores = loop_scores(detections, opportunities)
    # place recognition alone, shipped vocabulary: the top-scoring keyframe outside the window
    bows = [voc.transform(d) for d in orb_descriptors(grays, config.orb_features)]
    top1 = []
    for q in range(len(bows)):
        old = np.flatnonzero(stamps < stamps[q] - config.exclude_recent_s)
        if len(old):
            best = max(old, key=lambda m: bow_score(bows[q], bows[m]))
            top1.append((q, overlap(q, int(best)) >= CORRECT_OVERLAP))
    bow = loop_scores(top1, opportunities)
    return _row(
        scores, len(grays), det, loops, elapsed,
        bow_top1_precision=bow.precision, bow_top1_recall=bow.recall,
    )  # fmt: skip


def _row(scores, keyframes: int, det, loops, elapsed: float, **extra) -> dict:
    """One table row: the detector's loops scored against the ground truth."""
    return {
        "keyframes": keyframes,
        "stored": det.stats.places,
        "loops": len(loops),
        "correct": scores.correct,
        "precision": scores.precision,
        "recall": scores.recall,
        "opportunities": scores.opportunities,
        "ms_per_kf": 1e3 * elapsed / keyframes,
        **extra,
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
COLUMNS = ("sequence", "vocabulary", "KFs", "stored", "loops", "precision", "recall", "opport.")


def _sequence(text: str) -> tuple[str, int]:
    scene, _, seed = text.partition(":")
    if not seed.isdigit():
        raise argparse.ArgumentTypeError(f"expected SCENE:SEED, got {text!r}")
    return scene, int(seed)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--duration", type=float, default=40.0)
    parser.add_argument(
        "--sequences",
        type=_sequence,
        nargs="+",
        default=[("room", 611), ("warehouse", 611)],
        help="synthetic sequences SCENE:SEED to generate (default: room:611 warehouse:611)",
    )
    parser.add_argument(
        "--datasets",
        type=Path,
        nargs="*",
        default=[],
        help="EuRoC datasets with depth0 and ground truth instead of generating",
    )
    parser.add_argument("--rgbd", type=Path, nargs="*", default=[], help="RGB-D folders to score")
    parser.add_argument(
        "--vocabulary-file",
        type=Path,
        default=DEFAULT_VOCABULARY,
        help="a vocabulary .npz in place of the shipped one",
    )
    parser.add_argument(
        "--workdir",
        type=Path,
        default=None,
        help="keep generated datasets here (default: a temporary folder)",
    )
    args = parser.parse_args()
    console = Console(width=180)
    table = Table(title="Loop-closure detection vs ground-truth overlap")
    for col in (*COLUMNS, "false after PCM", "BoW top-1 P / R", "ms/KF"):
        table.add_column(col, justify="right")

    def row(name: str, variant: str, r: dict[str, float]) -> None:
        bow = (
            f"{r['bow_top1_precision']:.3f} / {r['bow_top1_recall']:.3f}"
            if "bow_top1_precision" in r
            else "-"
        )
        table.add_row(
            name,
            variant,
            str(r["keyframes"]),
            str(r["stored"]),
            str(r["loops"]),
            f"{r['precision']:.3f}",
            f"{r['recall']:.3f}",
            str(r["opportunities"]),
            str(r.get("false_after_pcm", "-")),
            bow,
            f"{r['ms_per_kf']:.1f}",
        )

    with tempfile.TemporaryDirectory() as tmp:
        tmp = args.workdir or tmp
        paths = list(args.datasets)
        for scene, seed in [] if paths or args.rgbd else args.sequences:
            out = Path(tmp) / f"{scene}_{seed}"
            if not (out / "mav0").is_dir():
                console.print(f"generating {scene} seed {seed} ({args.duration:.0f} s)...")
                generate(out, scene=scene, duration=args.duration, seed=seed)
            paths.append(out)
        for path in paths:
            for vocabulary, skip in VARIANTS:
                r = evaluate(path, vocabulary, skip, args.vocabulary_file)
                row(path.name, vocabulary if skip else f"{vocabulary}, every KF stored", r)
        for path in args.rgbd:
            for vocabulary in ("shipped", "incremental"):
                r = evaluate_rgbd(path, vocabulary, args.vocabulary_file)
                if vocabulary == "incremental":
                    r.pop("bow_top1_precision")  # the BoW stage is scored with the file
                row(path.name, f"{vocabulary}, depth-backed", r)
    console.print(table)


if __name__ == "__main__":
    main()
