"""Real-world conditions: clean vs ``difficult`` vs semi-real sequences, every stage, one table.

Usage::

    .venv/bin/python benchmarks/conditions.py [--seed 81] [--semi-real-seed 82] [--duration 20]
        [--scale 0.5] [--scenes room warehouse] [--work-dir /tmp/chimera_bench_conditions]

Sequences (generated into ``--work-dir``, reused when their ``chimera_synth.json`` matches):
each ``--scenes`` entry clean and with ``--impair difficult`` (same seed: same world, motion and
IMU noise; only the sensors' defects differ), and a semi-real V1_02 sequence (real EuRoC IMU
rows and real motion from ``../shared/data/euroc_extras/``, rendered cameras, clean images).

Per sequence:

* ``chimera run`` (sequential, defaults: auto-init, dense stereo map): VIO and PGO ATE, tracks
  per frame, loops found by the run's detector scored against the ground truth, and the map
  at the estimated poses from dense stereo;
* the maps at ground-truth poses from ``depth0`` (in synthetic data the renderer's exact depth,
  i.e. ground-truth depth: an upper bound, not a stereo-inertial result) and from dense stereo;
* the 2D mIoU of the ``semantic0`` labels the map fused (1 unless the labels were corrupted)
  next to the maps' 3D mIoU;
* exposure jumps (``impairments_exposure.csv``): KLT tracks carried into the jump frame vs the
  five frames before, with the exposure-normalized tracker and plain KLT, the frontend alone
  (rotation predicted from the raw gyro).

Loop scoring (a simple definition, stated here because ``benchmarks/lcd.py`` scores offline
detections): a detected loop is correct when its two keyframes' ground-truth views overlap by
>= 30 % (depth0 reprojection, ``view_overlap``); a keyframe is an opportunity when an older
keyframe outside the detector's exclusion window overlaps it by >= 50 %. Precision = correct /
detected; recall = opportunities with a correct loop / opportunities (numerator and denominator
over the same set). Timings are not reported: accuracy does not depend on the machine's load.
"""

from __future__ import annotations

import argparse
import json
import shutil
import sys
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from chimera.core.geometry import so3_exp
from chimera.datasets import generate, load_impairments
from chimera.eval import ate
from chimera.eval.map_metrics import evaluate_map_files
from chimera.io.euroc import EurocDataset
from chimera.io.tum import read_tum
from chimera.lcd.evaluation import view_overlap
from chimera.semantics.poses import interpolate_poses
from chimera.system import ChimeraConfig, run_system
from chimera.system.config import SystemConfig
from chimera.system.stages import PoseSourceStage
from chimera.vio.camera import StereoRig
from chimera.vio.config import FrontendConfig
from chimera.vio.frontend import StereoFrontend
from lcd import _cam_poses, _undistorted_depth
from tables import print_table

REPO = Path(__file__).resolve().parents[1]
EXTRAS = REPO.parent / "shared" / "data" / "euroc_extras"
MOTION = EXTRAS / "V1_02_medium_state_groundtruth_estimate0.csv"
IMU = EXTRAS / "V1_02_medium_excerpt_40s" / "mav0" / "imu0" / "data.csv"
JUMP_LOG = 0.15  # |log gain ratio| between consecutive frames counted as an exposure jump


@dataclass(frozen=True)
class Sequence:
    name: str
    path: Path
    kind: str  # clean | difficult | semi-real


def _synth(path: Path, want: dict[str, Any], **kwargs: Any) -> None:
    """Generate unless ``path`` already holds a dataset generated with the same settings."""
    info = path / "chimera_synth.json"
    if info.is_file():
        have = json.loads(info.read_text())
        if all(have.get(k) == v for k, v in want.items()):
            return
    print(f"generating {path} ...", flush=True)
    generate(path, overwrite=True, **kwargs)


def sequences(args: argparse.Namespace) -> list[Sequence]:
    out = []
    for scene in args.scenes:
        for kind in ("clean", "difficult"):
            path = args.work_dir / f"{scene}_{args.seed}_{kind}"
            imp = load_impairments("difficult", None) if kind == "difficult" else None
            want = {"scene": scene, "seed": args.seed, "image_scale": args.scale}
            _synth(
                path, want, scene=scene, duration=args.duration, seed=args.seed,
                scale=args.scale, impairments=imp,
            )  # fmt: skip
            out.append(Sequence(f"{scene} {kind}", path, kind))
    if not args.no_semi_real and MOTION.is_file():
        path = args.work_dir / f"v102_{args.semi_real_seed}"
        want = {"mode": "semi-real", "seed": args.semi_real_seed, "image_scale": args.scale}
        _synth(
            path, want, seed=args.semi_real_seed, scale=args.scale,
            duration=args.semi_real_duration, motion_from=MOTION, imu_from=IMU,
        )  # fmt: skip
        out.append(Sequence("V1_02 semi-real", path, "semi-real"))
    return out


def loop_scores(ds: EurocDataset, status: dict[str, Any], kf_stamps: np.ndarray) -> dict[str, Any]:
    """Precision/recall of the run's detected loops against ground-truth view overlap."""
    lc = status.get("loop_closure", {})
    detected = lc.get("detected", [])
    exclude_s = ChimeraConfig().loop_closure.exclude_recent_s
    # TUM stamps are float seconds (~100 ns off at EuRoC epochs): match to the nearest frame
    cams = ds.stereo_stamps_ns
    near = np.clip(np.searchsorted(cams, kf_stamps), 1, len(cams) - 1)
    near = np.where(kf_stamps - cams[near - 1] < cams[near] - kf_stamps, near - 1, near)
    kf_frames = [int(k) for k, s in zip(near, kf_stamps, strict=True) if abs(cams[k] - s) < 1e6]
    stamps_ns = cams[kf_frames]
    poses = _cam_poses(ds, stamps_ns)
    depth_cache: dict[int, np.ndarray] = {}

    def depth(k: int) -> np.ndarray:
        if k not in depth_cache:
            d = ds.frame(kf_frames[k]).depth
            assert d is not None
            depth_cache[k] = _undistorted_depth(ds, d)
        return depth_cache[k]

    t = (stamps_ns - stamps_ns[0]) * 1e-9
    t0 = stamps_ns[0] * 1e-9

    def index_of(stamp_s: float) -> int:
        return int(np.argmin(np.abs(t - (stamp_s - t0))))

    correct_q, n_correct = set(), 0
    for lp in detected:
        q, m = index_of(lp["query_stamp"]), index_of(lp["match_stamp"])
        if view_overlap(depth(q), depth(m), ds.cam0.K, poses[q], poses[m]) >= 0.3:
            n_correct += 1
            correct_q.add(q)
    opportunities = set()
    for q in range(len(t)):
        old = np.flatnonzero(t < t[q] - exclude_s)
        near = old[np.linalg.norm(poses[old, :3, 3] - poses[q, :3, 3], axis=1) < 2.0]
        K = ds.cam0.K
        if any(view_overlap(depth(q), depth(m), K, poses[q], poses[m]) >= 0.5 for m in near):
            opportunities.add(q)
    hits = len(correct_q & opportunities)
    return {
        "detected": len(detected),
        "precision": n_correct / len(detected) if detected else float("nan"),
        "recall": hits / len(opportunities) if opportunities else float("nan"),
        "opportunities": len(opportunities),
    }


def map_at_gt_poses(ds: EurocDataset, depth: str, out: Path) -> dict[str, Any]:
    """Map from ``depth`` at ground-truth poses, scored like ``chimera eval map``."""
    assert ds.ground_truth is not None
    poses, have = interpolate_poses(ds.ground_truth.trajectory(), ds.stereo_stamps_ns * 1e-9)
    cfg = ChimeraConfig()
    cfg.system = SystemConfig(
        sequential=True, mesher=False, pose_graph=False, loop_closure=False, mapping=True,
        depth_source=depth,
    )  # fmt: skip
    cfg.mapping.frame_stride = 4
    run_system(ds, cfg, out, poses=PoseSourceStage(poses, have, "ground truth"), config_name=None)
    sem = ds.root / "semantics"
    m = evaluate_map_files(out / "semantic_mesh.ply", sem / "gt_labeled_points.npz")
    return m.summary()


def jump_tracking(ds: EurocDataset, path: Path) -> dict[str, Any] | None:
    """Tracks carried into exposure-jump frames vs the frames before, normalized vs plain KLT."""
    csv = path / "impairments_exposure.csv"
    if not csv.is_file():
        return None
    gains = np.loadtxt(csv, delimiter=",", comments="#")[:, 1:3]
    step = np.abs(np.diff(np.log(gains), axis=0)).max(axis=1)
    jumps = [j + 1 for j in np.flatnonzero(step > JUMP_LOG) if j + 1 >= 6]
    if not jumps:
        return {"jumps": 0}
    rig = StereoRig.from_calibration(ds.cam0, ds.cam1)
    out: dict[str, Any] = {"jumps": len(jumps)}
    for name in ("normalized", "plain"):
        fe = StereoFrontend(rig, FrontendConfig())
        if name == "plain":
            fe._tracker.gain_threshold = float("inf")  # KLT without the exposure ratio
        tracked = np.zeros(len(ds))
        prev_t = None
        for k in range(len(ds)):
            f = ds.frame(k)
            R = None
            if prev_t is not None:
                sel = (ds.imu_stamps_ns > prev_t) & (ds.imu_stamps_ns <= f.stamp_ns)
                R = np.eye(3)
                for w in ds.imu_gyro[sel]:
                    R = R @ so3_exp(w * 0.005)
            tracked[k] = fe.process(f.stamp_ns, f.left, f.right, R).n_tracked
            prev_t = f.stamp_ns
        before = np.array([tracked[j - 5 : j].mean() for j in jumps])
        at = tracked[jumps]
        out[name] = float(np.mean(at / np.maximum(before, 1)))
        out[f"{name}_before"] = float(before.mean())
        out[f"{name}_at"] = float(at.mean())
    return out


def evaluate(seq: Sequence, work: Path) -> dict[str, Any]:
    ds = EurocDataset.open(seq.path)
    run_dir = work / "runs" / seq.path.name
    shutil.rmtree(run_dir, ignore_errors=True)
    cfg = ChimeraConfig()
    cfg.system.sequential = True
    print(f"{seq.name}: chimera run ...", flush=True)
    run_system(ds, cfg, run_dir, evaluate=True)
    metrics = json.loads((run_dir / "metrics.json").read_text())
    status = json.loads((run_dir / "status.json").read_text())
    assert ds.ground_truth is not None
    kf = read_tum(run_dir / "trajectory.tum")
    res: dict[str, Any] = {
        "sequence": seq.name,
        "init": status["initialization"]["method"],
        "ate_vio": ate(ds.ground_truth.trajectory(), kf, align="se3").stats["rmse"],
        "ate_pgo": metrics["pgo"].get("ate", {}).get("rmse", float("nan")),
        "tracks": status["tracked_features_per_frame"],
        "map_stereo_vio": metrics["map"],
    }
    res["loops"] = loop_scores(ds, status, (kf.stamps * 1e9).round().astype(np.int64))
    print(f"{seq.name}: maps at ground-truth poses ...", flush=True)
    res["map_depth0_gt"] = map_at_gt_poses(ds, "depth0", work / "maps" / f"{seq.path.name}_d0")
    res["map_stereo_gt"] = map_at_gt_poses(ds, "stereo", work / "maps" / f"{seq.path.name}_st")
    quality = seq.path / "semantics" / "labels_2d_quality.json"
    res["miou_2d"] = json.loads(quality.read_text())["miou_2d"] if quality.is_file() else 1.0
    res["jumps"] = jump_tracking(ds, seq.path)
    return res


def _f(x: Any, fmt: str = ".3f") -> str:
    if x is None or (isinstance(x, float) and np.isnan(x)):
        return "–"
    return format(x, fmt)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--seed", type=int, default=81, help="seed of the clean/difficult pairs")
    ap.add_argument("--semi-real-seed", type=int, default=82)
    ap.add_argument("--duration", type=float, default=20.0, help="clean/difficult length [s]")
    ap.add_argument("--semi-real-duration", type=float, default=None, help="default: all 39 s")
    ap.add_argument("--scale", type=float, default=0.5, help="image scale (1 = 752x480)")
    ap.add_argument("--scenes", nargs="+", default=["room", "warehouse"])
    ap.add_argument("--no-semi-real", action="store_true")
    ap.add_argument("--work-dir", type=Path, default=Path("/tmp/chimera_bench_conditions"))
    ap.add_argument("--json", type=Path, default=None, help="also write the results here")
    args = ap.parse_args()
    args.work_dir.mkdir(parents=True, exist_ok=True)
    print("command: " + " ".join([Path(sys.executable).name, *sys.argv]), flush=True)
    results = []
    for seq in sequences(args):
        results.append(evaluate(seq, args.work_dir))
        print(json.dumps(results[-1]), flush=True)  # each sequence as soon as it is scored
    if args.json is not None:
        args.json.write_text(json.dumps(results, indent=2))
    rows = []
    for r in results:
        mv, m0, ms = r["map_stereo_vio"], r["map_depth0_gt"], r["map_stereo_gt"]
        j = r["jumps"] or {}
        rows.append(
            {
                "sequence": r["sequence"],
                "init": r["init"],
                "ATE VIO [cm]": _f(100 * r["ate_vio"], ".2f"),
                "ATE PGO [cm]": _f(100 * r["ate_pgo"], ".2f"),
                "tracks/frame": _f(r["tracks"], ".0f"),
                "jump kept (plain KLT)": (
                    f"{_f(j['normalized'], '.2f')} ({_f(j['plain'], '.2f')}) x{j['jumps']}"
                    if "plain" in j
                    else "–"
                ),
                "loops P/R (n)": f"{_f(r['loops']['precision'], '.2f')}/"
                f"{_f(r['loops']['recall'], '.2f')} ({r['loops']['detected']})",
                "2D mIoU": _f(r["miou_2d"], ".2f"),
                "VIO+stereo RMSE [cm]/compl/mIoU": _map(mv),
                "GT poses+stereo": _map(ms),
                "GT poses+GT depth": _map(m0),
            }
        )
    print_table(
        f"Conditions (seeds: pairs {args.seed}, semi-real {args.semi_real_seed}; scale "
        f"{args.scale}; maps: RMSE cm / completeness / 3D mIoU; 'GT depth' = depth0, the "
        "renderer's exact depth)",
        rows,
    )


def _map(m: dict[str, Any]) -> str:
    if "accuracy_rmse" not in m:
        return "–"
    return f"{100 * m['accuracy_rmse']:.1f}/{m['completeness']:.2f}/{_f(m.get('miou'), '.2f')}"


if __name__ == "__main__":
    main()
